"""Settings for every test folder (tests/ and each plugin's tests/), loaded before any of them.

`pytest -n N` (make test) runs N workers on the machine's N cores, and OpenBLAS and OpenMP start one thread per
core in each of them: 2N busy threads on N cores. On the 2-core VM a vectorised IL2S query of 519 states took
5.8 ms with two such processes side by side against 1.8 ms alone or with one thread each (the probe check runs
thousands of them per fit), so each worker, and every process it starts (the CLI tests), keeps to one thread.
"""

import os

if os.environ.get("PYTEST_XDIST_WORKER"):
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # the libraries this process has loaded already (the environment is read at their start)
