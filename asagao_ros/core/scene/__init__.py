"""The scene: what is simulated (topology, bloom, variation, opening, wilt, the static
Model and the State a step changes). Imports no solver but to build the bloom.
"""
