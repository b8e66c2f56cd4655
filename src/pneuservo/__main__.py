"""``python -m pneuservo``: the ``pneuservo`` command (:func:`pneuservo.cli.main`)."""

from .cli import main

main()
