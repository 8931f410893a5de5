"""The paper's evaluation (Section V) reproduced on the simulator: ``groundstation evaluate``.

:mod:`~groundstation.evaluation.runs` runs the experiments, :mod:`~groundstation.evaluation.figures`
draws Fig. 4–7, :mod:`~groundstation.evaluation.report` writes report.md, and
:mod:`~groundstation.evaluation.cli` ties them to the command line.
"""

from groundstation.evaluation.cli import evaluate as evaluate
from groundstation.evaluation.runs import FULL as FULL
from groundstation.evaluation.runs import QUICK as QUICK
from groundstation.evaluation.runs import Budget as Budget
