"""Helpers shared by the tests (importable as `helpers.*`: `pythonpath = ["tests"]` in pyproject).

`curves`: synthetic L-curves; `recordings`: small synthetic recordings and trials; `bags`: ROS 1
bags written from synthetic samples; `task`: scripted monitors and fast task graphs.
"""
