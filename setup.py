"""dipp-til: PP-TIL personalised planning on DIPP with a Theseus planner."""

from setuptools import find_packages, setup

setup(
    name="dipp-til",
    version="0.1.0",
    description="PP-TIL (instance-based transfer imitation learning) on DIPP with a Theseus planner",
    packages=find_packages(include=["dipp_til", "dipp_til.*"]),
    python_requires=">=3.10",
    # torch==2.13.0 and theseus-ai==0.2.3 are installed by `make install` (see README / README "Quick start");
    # theseus is deliberately not listed here (its sdist declares scikit-sparse, which does not build).
    install_requires=[
        "numpy",
        "scipy",
        "protobuf",
        "tqdm",
        "pandas",
        "matplotlib",
        "scikit-learn",
    ],
)
