"""Run recordings: log format, recorder, reader, replay sources and export to rerun."""
