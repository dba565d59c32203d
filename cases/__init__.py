"""Scenes: validation and tutorial cases (importable as ``skinsim.cases``)."""
