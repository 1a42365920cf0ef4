"""ingest: operator sources (scripted operator, recorded file, UDP JSON, panel handle) -> Eq. 9 forces."""
