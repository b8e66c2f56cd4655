"""Gain tuning on a simulated rig (above :mod:`pneuservo.sim`: tuning runs closed loops).

:mod:`~pneuservo.tuning.procedure` is the paper's §2.8 procedure (force, position,
deadband and model stages, in that order) as budgeted coordinate searches; the shipped
defaults of :class:`~pneuservo.control.ApcGains` and of the baselines came from it
(docs/tuning.md).
"""
