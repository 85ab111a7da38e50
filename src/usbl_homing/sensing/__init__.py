"""sensing: see the README's architecture section."""
