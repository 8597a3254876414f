"""Where: mask proposals, foreground screening, NMS and slot binding."""
