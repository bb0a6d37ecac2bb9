"""The paper's experiment grids and figures: `python -m dipp_til.experiments EXPERIMENT`."""
