"""The files a learned deadband calibration goes to: the calibration, or its rejected values beside it.

A learning that converged is written where the user asked (``--out``). One that did not
converge (:func:`pneuservo.sim.learning.learning_problems` lists why) is written as
``<stem>.rejected.toml`` beside it, with a note saying why, and
:class:`CalibrationRejected` is raised (exit code
:data:`~pneuservo.control.calibration.EXIT_UNCONVERGED`, 4); with ``accept_unconverged``
it is written where asked, with the note and a warning. Used by ``pneuservo calibrate``,
on the simulated rig and on a rig (``--io``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

__all__ = ["CalibrationRejected", "SavedCalibration", "calibration_targets", "save_learned_calibration"]


class CalibrationRejected(Exception):
    """A learned calibration that did not converge: its values went to :attr:`rejected`, not to :attr:`out`."""

    def __init__(self, message: str, rejected: Path, out: Path):
        from ..control.calibration import EXIT_UNCONVERGED

        super().__init__(f"{message}; {out} was not written")
        self.rejected, self.out = rejected, out
        self.exit_code = EXIT_UNCONVERGED


@dataclasses.dataclass(frozen=True)
class SavedCalibration:
    """The file a learned calibration was written to; ``warning``: why it is there although it did not converge."""

    path: Path
    warning: str | None = None


def calibration_targets(out: Path, accept_unconverged: bool) -> list[Path]:
    """The calibration files a ``calibrate --out out`` may write: ``out``, and without ``accept_unconverged``
    :func:`~pneuservo.control.calibration.rejected_path` too (checked before the learning runs)."""
    from ..control.calibration import rejected_path

    return [out] if accept_unconverged else [out, rejected_path(out)]


def save_learned_calibration(cal, problems: list[str], out: Path, force: bool,
                             accept_unconverged: bool) -> SavedCalibration:
    """Write the learned calibration ``cal`` to ``out`` if it converged (``problems`` empty) or
    ``accept_unconverged`` (with a note and a warning); otherwise write its values to
    ``<stem>.rejected.toml`` beside ``out`` and raise :class:`CalibrationRejected`.

    ``force``: replace existing files (else :class:`~pneuservo.files.OutputExistsError`).
    """
    from ..control import save_calibration
    from ..control.calibration import rejected_path, unconverged_message

    if not problems:
        return SavedCalibration(save_calibration(cal, out, overwrite=force))
    message = unconverged_message(problems)
    why = f"did not converge: {'; '.join(problems)}"
    if accept_unconverged:
        cal = dataclasses.replace(cal, note=f"{cal.note}; written with --accept-unconverged, {why}".lstrip("; "))
        return SavedCalibration(save_calibration(cal, out, overwrite=force),
                                f"{message}; written anyway (--accept-unconverged)")
    cal = dataclasses.replace(cal, note=f"{cal.note}; REJECTED, {why}".lstrip("; "))
    raise CalibrationRejected(message, save_calibration(cal, rejected_path(out), overwrite=force), out)
