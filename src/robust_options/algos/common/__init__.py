"""What two or more of the library's algorithms share: stacked networks, replay-buffer pieces,
optimiser calls, the machine's threads and precision, and learning-rate schedules written as data.

Nothing here knows an algorithm; each algorithm's package (``rosac/``, ``arosac/``, ``baselines/``)
imports from here, never the other way.
"""
