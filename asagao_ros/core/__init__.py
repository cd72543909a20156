"""ROS-free numerics of the asagao model: numpy arrays in, numpy arrays out.

- :mod:`.topology`   nodes, springs, triangles with the paper's exact counts (Table 1)
- :mod:`.bloom`      the bloomed rest geometry built as the paper does (2.3)
- :mod:`.wilt`       the contraction schedule f(t) (2.4 (2))
- :mod:`.kernels`    spring forces and the exponential integrator (2.4 (3)-(4))
- :mod:`.collision`  node-face collision and its cost cuts (2.4 (5), 2.5)
- :mod:`.relaxation` the stability loop of a long step (2.4 (6))
- :mod:`.stability`  the largest stable short step tau
- :mod:`.penetration` an independent check that no node is inside the petal
- :mod:`.simulation` a scene's state and its long steps
"""
from .simulation import LongStepReport, SimConfig, Simulation  # noqa: F401
