"""What the monitor records, without Zenoh: Rerun recording, blueprint, alarms, replay, plots."""
