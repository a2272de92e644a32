"""The real-time side: clocks and the loop, process set-up, the shared-memory ring, the
device process, the logger process and the supervisor that starts and watches them."""
