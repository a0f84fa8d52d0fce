"""Experiments: the runner, the batched random-road study and the paper reproduction."""
