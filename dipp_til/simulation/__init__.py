"""Closed-loop log-replay simulation (`closed_loop_test.py`): `episode` (one scenario's simulator),
`policies` (observation batch → plan), `driver` (several scenarios per policy call), `scores`
(per-scenario metrics), `render` (GIF), `runner` (the test over files and models)."""
