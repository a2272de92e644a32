"""MCAP logs: format, writer, reader, recovery, replay, export, info and plots."""
