"""The adversarial training module (paper Section 4.3) and its two baselines (Section 5).

Three defences retrain the clean agents of many maps, each as one batched job:
``"gb"``, gradient-band "1:N" training (the paper's method), ``"traditional"`` adversarial
training and ``"gr"`` input-gradient regularisation (Ross and Doshi-Velez 2018). Modules, in
the order a defence runs them:

- :mod:`gradband.defence.config` -- :class:`~gradband.defence.config.DefenceConfig`,
  :data:`~gradband.defence.config.METHODS` (the one list of the methods), their names
  (imports neither PyTorch nor NumPy);
- :mod:`gradband.defence.split` -- each map's valid sample space ``V`` and its train / test
  split (the fair and the paper protocol);
- :mod:`gradband.defence.gradient_band`, :mod:`gradband.defence.traditional`,
  :mod:`gradband.defence.gradient_regularisation` -- what each method trains on, and GR's
  penalised trainer;
- :mod:`gradband.defence.retrain` -- the batched retraining the three share;
- :mod:`gradband.defence.second_validation` -- ``agent_new`` attacked with ``V`` and a second
  CDG round;
- :mod:`gradband.defence.records` -- per-example, per-map and per-size results;
- :mod:`gradband.defence.defend` -- :func:`~gradband.defence.defend.defend`, one method for many
  maps; :mod:`gradband.defence.compare` -- :func:`~gradband.defence.compare.compare_defences`,
  all of them on the same splits.

This package imports none of them, so importing :mod:`gradband.defence.config` stays light.
"""
