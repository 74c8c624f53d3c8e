"""The robot over LCM: the station's ports from Drake's Panda LCM messages, and a simulated
driver that serves the simulated station the way drake-franka-driver serves a Panda
(docs/architecture.md §2.1)."""
