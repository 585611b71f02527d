"""Bundled robots, systems and pretrained models."""
