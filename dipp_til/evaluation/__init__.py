"""Open-loop evaluation: metrics (pure, value + valid mask), inference, runner, paper tables."""
