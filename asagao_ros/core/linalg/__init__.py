"""Linear algebra of the Newton solver: 3x3 block Cholesky and PSD projections.
"""
