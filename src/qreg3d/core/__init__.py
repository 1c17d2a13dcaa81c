"""The paper's maths (Q-REG, section 3): local surfaces, one-point hypotheses, scoring, local optimisation, trust, and the batched torch solver."""

__all__: list[str] = []
