"""The rest-state solver: Newton on the elastic energy with an IPC contact barrier and
a cell-volume barrier (not in the paper).
"""
