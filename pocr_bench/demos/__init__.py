"""Scripted experts, keyframe discovery and demo datasets."""
