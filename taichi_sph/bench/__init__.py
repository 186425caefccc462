"""``python -m taichi_sph bench``: the validation groups against analytic and
experimental data (``runs``, ``validation``), the throughput cases (``perf``) and their
charts (``plots``); ``command`` parses the flags."""
