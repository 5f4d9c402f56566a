"""WBC training on MuJoCo Warp with rsl-rl-lib: environment (env.py), reward terms (terms.py), tables (config.py)."""
