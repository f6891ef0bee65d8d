"""Not public: test and benchmark scaffolding. Nothing outside tests/, benchmarks/ and the simulated stands of
``heli-sitl identify --simulate`` may build on it, and it may change without notice (docs/api.md).

* ``generator``: the gap benchmark's logs: the model flown with withheld effects written apart from the
  candidate library (heli_sitl.gap);
* ``experiments``, ``study``: simulated stand sessions of section 4 with a human-like pilot and the
  identification studies over them (recovery, bias decomposition, Table II, the coupled check);
* ``logwriters``: minimal ULog and DataFlash writers for replay fixtures.
"""
