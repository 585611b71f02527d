"""warp_etaik._src.sim."""
