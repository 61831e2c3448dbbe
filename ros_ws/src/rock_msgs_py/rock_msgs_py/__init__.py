"""rock_msgs_py."""
