"""Real robot backends of :class:`vitac.runtime.robot.Robot` (ABB YuMi over EGM) and their test peers."""
