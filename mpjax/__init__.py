"""mpjax: self-motion as a structural prior for cognitive maps, in pure JAX.

Subpackages follow the paper's Methods:

- ``mpjax.motion``  simulated rodent trajectories and centre-surround place-cell codes
- ``mpjax.pi``      surrogate spikes, the five path-integration cells, PI training and
sweeps
- ``mpjax.nn``      layers (dense, conv, norms), ResNet-18, self-attention
- ``mpjax.pc``      the predictive-coding model, its losses and training
- ``mpjax.metrics`` T(k), C(k), H(k), LCMC(k), position probe, gridness, landmarks
- ``mpjax.sim``     MuJoCo/MJX quadruped worlds, cameras, navigation, datasets
- ``mpjax.optim``   Adam/AdamW, SGD(+Nesterov), clipping, OneCycle
"""

__version__ = "0.1.0"
