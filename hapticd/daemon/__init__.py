"""``hapticd serve``: the daemon, its control socket protocol and systemd's notify."""
