"""A model of the user's rig from their own measurements: ``pneuservo identify``.

Fit :class:`~pneuservo.plant.rig_params.RigParams` fields (by default each valve's flow
capacity, overlaps and leakage, Coulomb and viscous friction, the dead volumes, the moving
mass) so that pneuservo's simulated rig, driven by the logged valve commands, reproduces
the logged position and chamber pressures (simulation-error minimisation). docs/identify.md
is the user's guide.

* :mod:`~pneuservo.identify.logs` — checking logs (Parquet, runtime streams, CSV; read by :func:`pneuservo.sim.logs.open_log`);
* :mod:`~pneuservo.identify.excitation` — the recommended blocked-rod and free-rod programmes;
* :mod:`~pneuservo.identify.replay` — the logged commands replayed on many candidate rigs at once;
* :mod:`~pneuservo.identify.fields` — the fitted fields (which ones: :func:`fit_fields`), their search coordinates and bounds;
* :mod:`~pneuservo.identify.problem` — logs, fields and held-back blocks as one replayed cost (:class:`FitSettings`);
* :mod:`~pneuservo.identify.fit` — the optimiser and the model structure (:func:`identify`);
* :mod:`~pneuservo.identify.delay` — the lines' transport delay of the extended structure;
* :mod:`~pneuservo.identify.intervals` — the fitted fields' confidence intervals (a delete-one-block jackknife);
* :mod:`~pneuservo.identify.report` — errors, confidence intervals, undetermined fields, verdict, plausible rigs, overlays, files;
* the speed and recovery benchmark is :mod:`pneuservo.bench.identify`.

Quick use::

    from pneuservo.identify import identify, read_log, write_outputs
    logs = [read_log(p, rig.control_period, rig.sensors.position_range, rig.supply.pressure) for p in paths]
    result = identify(logs, rig)
    write_outputs(result, "fit/rig.toml")
"""

from ..sim.logs import ColumnMap, load_column_map
from .excitation import Programme, blocked_programme, free_programme, load_programme, recommended_programmes
from .fields import DEFAULT_FIELDS, EXTENDED_FIELDS, FieldChoice, fit_fields, fittable_names
from .fit import FitSettings, Identification, identify
from .logs import MeasuredLog, read_log
from .report import fit_report, report_markdown, write_outputs

__all__ = ["identify", "Identification", "FitSettings", "read_log", "load_column_map", "ColumnMap", "MeasuredLog",
           "DEFAULT_FIELDS", "EXTENDED_FIELDS", "FieldChoice", "fit_fields", "fittable_names", "fit_report", "report_markdown", "write_outputs", "Programme",
           "blocked_programme", "free_programme", "recommended_programmes", "load_programme"]
