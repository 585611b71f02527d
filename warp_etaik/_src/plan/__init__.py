"""warp_etaik._src.plan."""
