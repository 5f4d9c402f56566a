"""The Unitree Go2 with an ARX5 arm: go2_arx5.xml (robot), scene.xml (its world), spec.py (its facts)."""
