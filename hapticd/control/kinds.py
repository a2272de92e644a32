"""The names of the estimator kinds and ΔP-PC variants, without the sections around them:
the CLI offers them as choices and must not pay for building every config section."""

__all__ = ["ESTIMATOR_KINDS", "PC_VARIANTS"]

ESTIMATOR_KINDS = ("levant", "fdm", "implicit", "fdm_lowpass", "hgo")
PC_VARIANTS = ("paper", "ve")
