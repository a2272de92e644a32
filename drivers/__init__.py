"""Device drivers for hapticd: the simulated plant and the hardware back-ends.

A driver speaks what the hardware speaks: it reads encoder counts and takes a current
command in amperes. The interface and the plug-in table are in :mod:`hapticd.drivers.base`.
"""
