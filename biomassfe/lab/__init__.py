"""Element lab: homogeneous element tests at one material point, and their replay.

* :mod:`biomassfe.lab.program` — the loading vocabulary: components, :class:`~.program.Control`
  (``strain``/``stress``), :class:`~.program.Stop`, :class:`~.program.LoadStage`
  (``make_stage``), :class:`~.program.Program` and the :class:`~.program.History` a run writes,
* :mod:`biomassfe.lab.driver` — the mixed stress/strain-control driver
  (:func:`~.driver.run_element`: program in, history out),
* :mod:`biomassfe.lab.output` — histories as recordings (:func:`~.output.run_program`:
  program in, recording out),
* :mod:`biomassfe.lab.programs` — the named tests (oedometer, isotropic compression, drained
  triaxial, plane-strain simple shear) as programs with physically named SI arguments,
* :mod:`biomassfe.lab.replay` — a recording's loading re-run through a model
  (:func:`~.replay.replay`: seating, denoised driving paths, substeps),
* :mod:`biomassfe.lab.denoise` — the denoised paths of noisy driving channels,
* :mod:`biomassfe.lab.plot` — the panels a user wants for each test,
* :mod:`biomassfe.lab.cli` — ``biomassfe element ...``.

Recordings (the CSV format users bring) live in :mod:`biomassfe.recordings`; how the pieces fit
together is in ``docs/architecture.md``.
"""
