"""Tasks as data: the task-file reader and validator, and the success vocabulary."""
