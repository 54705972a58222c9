"""Figures, tables and report helpers."""
