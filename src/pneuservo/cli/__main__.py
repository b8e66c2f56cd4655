"""``python -m pneuservo.cli``: the ``pneuservo`` command."""

from . import main

main()
