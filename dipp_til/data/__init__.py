"""WOMD data: TFRecord/Scenario I/O (`tfrecord`, `schema`, `womd`), frame extraction (`frames`),
synthetic scenarios (`synth`), the frame dataset (`dataset`), user sets (`users`), and the
`python -m dipp_til.data {process,synth,users}` commands. Import submodules directly; this package
imports nothing at import time.
"""
