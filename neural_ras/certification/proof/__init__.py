"""``ras.mode=sound``: robust mode's values proven for every disturbance signal in the box.

:func:`prove_run` proves a problem's chained, finish and R-CLVF grid values (:mod:`.sweep`, :mod:`.invariance`,
bounds in :mod:`.bounds` on the cells of :mod:`.cells`; by default the sets are of the proof's own held-step
values, :mod:`.held_values`) and keeps the candidates in the proven set;
:class:`ProvenController` rebuilds the controller a run proved.
"""

from neural_ras.certification.proof.controller import ProvenController, ProvenLoop
from neural_ras.certification.proof.run import PROOF_FILE, ProofRun, prove_run
from neural_ras.certification.proof.settings import ProofSettings

__all__ = ["PROOF_FILE", "ProofRun", "ProofSettings", "ProvenController", "ProvenLoop", "prove_run"]
