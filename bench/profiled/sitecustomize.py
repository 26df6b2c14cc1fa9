"""The benchmarks' profiler wrapper, put in front of a node from outside the product.

``bench.suite`` prepends this folder to ``PYTHONPATH`` and sets ``ZO_BENCH_PROFILE=DIR``;
Python then imports this module at start-up in every process of the run. Nothing is
measured until the benchmark sends ``SIGUSR2`` (once the run has started, so start-up and
discovery are left out); from then on cProfile counts the main thread's process time, and
at exit the statistics go to ``DIR/<pid>.prof``. Not SIGUSR1: every node registers that
for its stack dumps (``zo_msgs_py.runtime.STACK_SIGNAL``, after this module has run), which
took the signal from the profiler and left the bench's profile tables empty
(2026-12-24).
"""

import os

_folder = os.environ.get("ZO_BENCH_PROFILE")
if _folder:
    import atexit
    import cProfile
    import signal
    import time

    _profile = cProfile.Profile(time.process_time)
    _started: list[bool] = []

    def _start(_signum: int, _frame: object) -> None:
        if not _started:
            _started.append(True)
            _profile.enable()

    def _dump(folder: str = _folder) -> None:
        if _started:
            _profile.disable()
            os.makedirs(folder, exist_ok=True)
            _profile.dump_stats(os.path.join(folder, f"{os.getpid()}.prof"))

    signal.signal(signal.SIGUSR2, _start)  # bench.suite.PROFILE_SIGNAL
    atexit.register(_dump)
