"""warp_etaik: execution-time-aware inverse kinematics for dual-arm robots on NVIDIA Warp."""

__version__ = "0.1.0"
__all__ = []
