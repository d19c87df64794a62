"""Model-discrepancy diagnosis: recordings -> mismatch -> candidate physics -> refit -> report.

Given recordings of element tests and a base constitutive model, :func:`diagnose`

1. replays every recording's loading program (:mod:`.replayer`: a :class:`Replayer` protocol,
   so that hopper or inclined-plane recordings can be replayed by their scenarios later; the
   element lab is the first implementation),
2. calibrates the base model's parameters on them (:mod:`.fitting`: a generic bounded,
   multi-start least squares of any model factory, base and mechanism parameters together),
3. decides whether a mismatch beyond noise remains (:mod:`.stats`: difference-based noise,
   reduced chi-square, lag-1 autocorrelation, effective sample size, BIC),
4. locates it in windows labelled by what the material was doing (:mod:`.locate`) and reads
   its signatures (:mod:`.signatures`: early peak, creep in holds, soft unloading, ...),
5. attributes it to one mechanism of ``constitutive.extensions`` or says ``none`` /
   ``unexplained``: stages over one frozen :class:`~.problem.Problem`, each returning a frozen
   result: :mod:`.screening` (a :class:`~.screening.Screen` per mechanism and form, with the
   fittable parameters of :mod:`.candidates`), :mod:`.refitting` (a
   :class:`~.refitting.Refit`), :mod:`.heldout` (a :class:`~.heldout.Heldout` check) and
   :mod:`.decision` (a :class:`~.decision.Decision`); :mod:`.pipeline` runs them,
6. reports figures, numbers and the verdict in words (:mod:`.report`).

What the diagnosis knows of each mechanism (its forms, free parameters, the signatures that
point to it, the strengths the benchmark hides it at) is its declaration in
:data:`constitutive.extensions.REGISTRY`.

``biomassfe diagnose`` and ``biomassfe diagnose-benchmark`` (:mod:`.cli`) are the command
line; :mod:`.synthetic`, :mod:`.variants` and :mod:`.benchmark` make and score the cases with
a concealed mechanism.
"""

from .pipeline import VERDICTS, Diagnosis, diagnose
from .problem import Settings
from .replayer import ElementReplayer, Replayer, ReplayerSet
from .report import write_report

__all__ = ["VERDICTS", "Diagnosis", "ElementReplayer", "Replayer", "ReplayerSet", "Settings",
           "diagnose", "write_report"]
