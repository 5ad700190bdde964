"""Direct collocation of HZD gaits: the NLP object, the gait problem, initial guesses."""

from hzdjax.collocation.gait import TARGETS, Gait, GaitConfig, GaitProblem
from hzdjax.collocation.guess import generic_guess, generic_guess_batch
from hzdjax.collocation.nlp import FlatFunctions, Sparsity, StageBlocks, StageNLP, flat_functions

__all__ = [
    "TARGETS",
    "FlatFunctions",
    "Gait",
    "GaitConfig",
    "GaitProblem",
    "Sparsity",
    "StageBlocks",
    "StageNLP",
    "flat_functions",
    "generic_guess",
    "generic_guess_batch",
]
