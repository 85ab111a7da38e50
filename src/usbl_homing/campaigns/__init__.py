"""campaigns: see the README's architecture section."""
