"""Print the paper's table read as the fractions of ONE map's examples per size
(``gradband.report.paper.one_map_readings``), with the chance of so many exact fractions if the
figures were means over 1,000 maps:

    PYTHONPATH=src python results/paper-scale/paper_fractions.py

Columns: N; M_total = 2 (N - 1), CDG's sample space of one map; the paper's generation precision
and the k / M_total that rounds to it (else the nearest k and its distance in points); the paper's
GB immune precision and the j / k that rounds to it (else every j / m, m <= M_total, that does).
"""

from __future__ import annotations

import argparse

from gradband.report.paper import one_map_readings, tail_probability


def main() -> None:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    rows = one_map_readings()
    print("| N | M_total = 2(N-1) | generation % | k / M_total | immune % | j / k | other j / m (m <= M_total) |")
    print("|---:|---:|---:|---|---:|---|---|")
    for r in rows:
        if r.successes is not None:
            gen = f"{r.successes}/{r.examples} = {100 * r.successes / r.examples:.4f}"
        else:
            gen = f"none (nearest {r.nearest_successes}/{r.examples}, {100 * r.generation_gap:.4f} points off)"
        if r.immune_numerator is not None and r.successes is not None:
            imm = f"{r.immune_numerator}/{r.successes} = {100 * r.immune_numerator / r.successes:.4f}"
        else:
            imm = "none"
        others = ", ".join(f"{j}/{m}" for j, m in r.smallest_denominators if m != r.successes) or "none"
        print(
            f"| {r.size} | {r.examples} | {100 * r.generation:.2f} | {gen} | {100 * r.immune:.2f} | {imm} | {others} |"
        )
    gen_hits = sum(r.successes is not None for r in rows)
    imm_hits = sum(r.immune_numerator is not None for r in rows)
    p_gen = tail_probability([r.hit_chance for r in rows], gen_hits)
    p_imm = tail_probability([r.immune_hit_chance for r in rows if r.successes is not None], imm_hits)
    print()
    print(
        f"Generation: {gen_hits} of {len(rows)} sizes are exactly k / 2(N-1) (to the printed rounding). If each "
        f"figure were a two-decimal share drawn uniformly from [90, 100] % (the null model of a mean over many "
        f"maps), that would happen with probability {p_gen:.1e}."
    )
    print(
        f"Immune: at {imm_hits} of those {gen_hits} sizes the immune figure is exactly j / k with the same k; "
        f"chance under the same null model {p_imm:.1e}."
    )


if __name__ == "__main__":
    main()
