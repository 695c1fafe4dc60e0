"""The application: what the command line runs, each study writing its own report.

* :mod:`~lmpcil.studies.settings`, :mod:`~lmpcil.studies.training`,
  :mod:`~lmpcil.studies.evaluation`, :mod:`~lmpcil.studies.runs` -- one experiment: its
  settings, training, closed-loop evaluation and run directory (``lmpcil train``,
  ``lmpcil evaluate``).
* :mod:`~lmpcil.studies.reproduce` and :mod:`~lmpcil.studies.report` -- the paper's
  reproduction (``lmpcil reproduce``) and its report.
* :mod:`~lmpcil.studies.compare` -- the QP-MPC vs NLP-MPC study (``lmpcil compare``).
* :mod:`~lmpcil.studies.bench` -- the layer's benchmark against its peers (``lmpcil bench``).
* :mod:`~lmpcil.studies.sweep` and :mod:`~lmpcil.studies.parallel` -- grids of runs, in
  process or on Ray (``lmpcil sweep``).
* :mod:`~lmpcil.studies.lap` -- one closed-loop lap (``lmpcil lap``).
* :mod:`~lmpcil.studies.tables` -- the markdown tables and numbers every report uses.

Nothing here is imported by ``import lmpcil``; import the modules themselves.
"""
