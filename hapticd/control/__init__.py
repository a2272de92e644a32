"""The paper's Fig. 2 and nothing else: estimators, ΔP-PC, virtual wall, protocol, the
controller that chains them, the safety layer, the per-tick record and the wall-hit
metrics. Imports nothing of hapticd outside this package."""
