"""``nidaqmx.system`` (its watchdog module)."""
