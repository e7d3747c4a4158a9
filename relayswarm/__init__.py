"""relayswarm: self-deploying robotic router swarms (command line and launcher)."""

__version__ = "0.1.0"
