"""Rerun monitor of the stack: live views and violation alarms.

Not built yet: it has its own issue, after the distributed stack.
"""
