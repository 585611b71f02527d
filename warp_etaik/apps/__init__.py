"""warp_etaik.apps."""
