"""What every process of the stack shares: messages, configuration, the runner and the CLI."""
