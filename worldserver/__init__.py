"""The world simulator: map, motion, radio, sensors and metrics, with transport kept at the edge."""
