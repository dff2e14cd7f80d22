"""Learning algorithms for robust options."""

__all__: list[str] = []
