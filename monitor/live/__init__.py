"""The monitor's Zenoh node: subscriptions, the worker loop, the terminal, the live viewer."""
