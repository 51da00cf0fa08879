"""Evaluation: trial outcomes (paper IV-D), closed-loop evaluation on the simulator, tables and reports.

- :mod:`~vitac.runtime.evaluation.outcome`: the one outcome classifier and its table
  (Wilson intervals), used by the controller, the simulator's collection, ``vitac eval`` and
  ``vitac report``;
- :mod:`~vitac.runtime.evaluation.config`: :class:`EvalConfig`, what an evaluation runs;
- :mod:`~vitac.runtime.evaluation.seeds`: the trials' scene seeds;
- :mod:`~vitac.runtime.evaluation.run`: :func:`run_trial`, :func:`run_evaluation` (the
  tracing controller on the simulator);
- :mod:`~vitac.runtime.evaluation.table`: the per-object / overall table of an evaluation;
- :mod:`~vitac.runtime.evaluation.plot`: its figure (paper Fig. 6; matplotlib, optional);
- :mod:`~vitac.runtime.evaluation.paired`: two evaluations on the same scenes, trial by trial
  (exact McNemar test; ``make ablation``'s "paired with Ours");
- :mod:`~vitac.runtime.evaluation.outcome_label`: a person's verdict on a recorded trial;
- :mod:`~vitac.runtime.evaluation.report`: the table of labelled recordings (``vitac report``).

Import from the submodules: this file re-exports nothing, because the submodules sit on
both sides of the controller (the classifier below it, the runner above it), and a package
that re-exported the runner would make every user of the classifier import the controller
(a circle, which tests/test_dependency_rule.py refuses).
"""
