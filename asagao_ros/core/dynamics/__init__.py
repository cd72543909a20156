"""The paper's dynamics: short steps of the exponential integrator, node-face collision
and the stability loop of a long step (2.4 (3)-(6), 2.5).
"""
