"""
The machinery the package's tabular algorithms share (as ``stable_baselines3.common``): the update rule over arrays
(:mod:`~sb3_tripleqa.common.core`), the compiled-world contract (:mod:`~sb3_tripleqa.common.contract`) and the
compiled loop (:mod:`~sb3_tripleqa.common.compiled`), the tabular policies, the constraint callbacks, the evaluation of
a deployed policy, and the save format's checks.
"""
