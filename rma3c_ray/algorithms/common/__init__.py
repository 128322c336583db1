"""Parts shared by the algorithm family: the algorithm base (``family``), the task settings every config
inherits (``task_config``), the joint replay buffer, the env runner and the configs' training perturbations."""
