"""The robot_sim node's Zenoh shell: the tick loop, the command link, the operator's controls."""
