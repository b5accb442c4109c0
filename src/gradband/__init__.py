"""gradband: dominant adversarial attacks on A3C path finding and gradient-band adversarial training.

Implements Chen et al., "Gradient Band-based Adversarial Training for Generalized Attack Immunity
of A3C Path Finding". Each step of the paper lives in a module named after it:

- :mod:`gradband.world.maps` — grid maps, generation, formats, BFS distances;
- :mod:`gradband.world.env` / :mod:`gradband.world.vec_env` — the path-finding environment (single, batched);
- :mod:`gradband.world.render` — matplotlib and ASCII drawings of maps.

Importing the package has no side effects; the Gymnasium id ``gradband/GridPath-v0`` is
registered by :func:`gradband.world.env.register_envs`, or by ``gymnasium.make("gradband.world.registration:gradband/GridPath-v0")``.
"""

from gradband.errors import CheckpointError, ConfigError, GradbandError, MapError
from gradband.world.map_files import load_map, save_map
from gradband.world.maps import GridMap, generate_maps, generate_random_map

__version__ = "0.1.0"

__all__ = [
    "CheckpointError",
    "ConfigError",
    "GradbandError",
    "GridMap",
    "MapError",
    "__version__",
    "generate_maps",
    "generate_random_map",
    "load_map",
    "save_map",
]
