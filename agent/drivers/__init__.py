"""Driver implementations: `sim` talks to the relayswarm world server over zenoh."""
