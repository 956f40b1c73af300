"""Helpers shared by the tests (importable as `helpers.*`: `pythonpath = ["tests"]` in pyproject).

`curves`: synthetic L-curves; `recordings`: small synthetic recordings and trials; `bags`: ROS 1
bags written from synthetic samples; `task`: scripted monitors and fast task graphs; `ws_client`:
a minimal WebSocket client for the live viewer; `ros`: helpers of the live ROS 1 tests; `browser`:
the headless browser; `system`: skip-or-fail (under CI) for a missing system program;
`benchmarks`: the scripts of `benchmarks/` imported as modules.
"""
