"""IL2S for dsbench: a learned nominal DS projected onto the decrease condition of a learned
Lyapunov function, so that every fitted model is globally exponentially stable by construction."""
