"""io: see the README's architecture section."""
