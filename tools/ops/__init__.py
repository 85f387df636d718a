"""Operations: running, recording, replaying, watching and driving the robot and its bus."""
