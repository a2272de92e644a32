"""``nidaqmx.types`` (the named tuples used here)."""

import collections

AOExpirationState = collections.namedtuple(
    "AOExpirationState", ["physical_channel", "expiration_state", "output_type"])
