"""control: see the README's architecture section."""
