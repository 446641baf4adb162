"""The thin ROS 2 shell: the node, message conversions (the one place messages meet arrays), markers, the player."""
