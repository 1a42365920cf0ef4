"""Recorded sessions: one MCAP reader (reader), replay, re-simulation (resim, compare), metrics and the report
(figures). The writer side is `locoman.recorder`."""
