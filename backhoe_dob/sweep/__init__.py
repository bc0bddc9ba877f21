"""Sweeps, sensitivity and tuning of the dig cycle (``backhoe-dob sweep`` and ``tune``).

ROS-free like the core: a spec (:mod:`.spec`) expands into runs, each a resolved flat
parameter set and a noise seed; workers (:mod:`.worker`) step chunks of them together with
:func:`~backhoe_dob.core.sim.simulator.simulate_batch`, on a local process pool or a Dask
cluster (:mod:`.engine`); finished rows stream to a journal so a killed sweep resumes
(:mod:`.store`); :mod:`.report` makes the tables, plots and sensitivity indices and
:mod:`.tuning` searches gains with Optuna.  The format and a study: ``docs/sweeps.md``.
"""
