"""An example PPE source term: DDAF's divergence with an extra diagonal term of its own.

The whole of what adding a source term takes: one class, registered by its decorator,
with its name, description, citation and one option of its own
(``numerics.example_diagonal``), which adds kappa (1/m^2) to every PPE row's diagonal.
"""

from __future__ import annotations

from dataclasses import dataclass

from mpsflow.methods import SOURCE_TERMS, SourceContext
from mpsflow.methods.sources import DDAF
from mpsflow.registry import option


@SOURCE_TERMS.register
@dataclass(frozen=True)
class DiagonalDDAF(DDAF):
    """DDAF (the paper's eq. 32) with kappa added to the diagonal of every PPE row."""

    name = "example-diagonal-ddaf"
    description = "DDAF with an extra PPE diagonal kappa (a test example)"
    citation = "tests/plugins/example_source.py"
    kappa: float = option("example_diagonal", 0.0, "extra PPE diagonal kappa", "1/m^2", ge=0)

    def diagonal(self, ctx: SourceContext) -> float:
        return self.kappa
