"""The whole-body controller (import name ``umi_wbc``): its observation builder (obs.py, shared by training and
runtime), torch geometry, and its training on MuJoCo Warp (umi_wbc.train, needs the ``train`` extra)."""
