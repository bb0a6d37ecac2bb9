"""`python -m dipp_til.data.synth ...` (same as `python -m dipp_til.data synth ...`)."""

from dipp_til.data.synth.cli import main

raise SystemExit(main())
