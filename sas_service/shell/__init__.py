"""The SAS service's Zenoh shell: links, intake, telemetry, rejoin, records, queries."""
