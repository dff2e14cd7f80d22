"""Evaluation of option sets against adversaries."""

__all__: list[str] = []
