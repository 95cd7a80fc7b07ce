"""CLF-GMR for dsbench: a Gaussian-mixture-regression motion model made globally stable at query
time by a learned control Lyapunov function (a weighted sum of asymmetric quadratic functions)."""
