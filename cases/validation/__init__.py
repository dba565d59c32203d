"""Analytic validation cases."""
