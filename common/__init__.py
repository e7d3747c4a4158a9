"""Contracts shared by the world server and the agents: wire messages, keys, config, radio."""
