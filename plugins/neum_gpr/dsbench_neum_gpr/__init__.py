"""NEUM-GPR for dsbench: exact GP regression of the demo velocities, made globally stable online by
a learned neural energy function with a unique minimum (Jin et al., IEEE T-RO 2023)."""

__version__ = "0.3.0"
