"""The stack runner: launch, supervise, access and keys, records, verdict, link watching."""
