"""SEDS, the stable estimator of dynamical systems (Khansari-Zadeh & Billard 2011), for dsbench.

The learner lives in :mod:`dsbench_seds.learner`; importing this package imports nothing heavy.
"""
