"""``nidaqmx.system.watchdog.WatchdogTask`` over a simulated device."""

from nidaqmx import _sim
from nidaqmx.constants import WatchdogAOExpirState
from nidaqmx.errors import DaqError
from nidaqmx.types import AOExpirationState

__all__ = ["WatchdogTask", "AOExpirationState"]


class WatchdogTask:
    """Creates a task that controls the watchdog timer of a device; the timer activates
    when the task starts (nidaqmx's docstring). ``timeout`` -1: never expires."""

    def __init__(self, device_name, task_name="", timeout=10, grpc_options=None):
        _sim.runtime()
        self._device = _sim.device(device_name)
        self._watchdog = self._device.watchdog(float(timeout))
        self._closed = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def cfg_watchdog_ao_expir_states(self, expiration_states):
        for state in expiration_states:
            if not isinstance(state, AOExpirationState):
                raise TypeError("expiration_states must be AOExpirationState tuples")
            if not isinstance(state.output_type, WatchdogAOExpirState):
                raise TypeError("output_type must be a WatchdogAOExpirState")
            self._watchdog.set_ao_state(state.physical_channel, float(state.expiration_state),
                                        state.output_type)
        return list(expiration_states)

    @property
    def expired(self):
        if not self._watchdog.running:
            raise DaqError("Specified property cannot be read while the task is not "
                           "running.", -200973)
        return self._watchdog.is_expired()

    def start(self):
        self._watchdog.start()

    def stop(self):
        self._watchdog.running = False

    def reset_timer(self):
        self._watchdog.reset()

    def clear_expiration(self):
        self._watchdog.clear()

    def close(self):
        if not self._closed:
            self._closed = True
            self._watchdog.running = False
