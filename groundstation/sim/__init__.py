"""Fast simulator (virtual time, no sockets) and campaigns."""
