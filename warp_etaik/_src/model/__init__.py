"""warp_etaik._src.model."""
