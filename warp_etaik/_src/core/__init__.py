"""warp_etaik._src.core."""
