"""The IK solver's internals: the fused solve path."""
