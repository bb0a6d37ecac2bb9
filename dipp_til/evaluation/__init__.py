"""Open-loop evaluation (SPEC §10): metrics (pure, value + valid mask), inference, runner, paper tables."""
