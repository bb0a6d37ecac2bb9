"""The paper's experiment grids and figures (SPEC §11): `python -m dipp_til.experiments EXPERIMENT`."""
