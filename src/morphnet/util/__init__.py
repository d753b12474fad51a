"""Helpers every layer may use: progress lines, typed options from mappings, atomic files, the version."""
