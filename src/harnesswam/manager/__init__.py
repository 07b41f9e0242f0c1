"""The Task Manager: schema of reasoner outputs, prompts, reasoners."""
