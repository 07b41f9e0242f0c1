"""The Task Manager: the reasoner's reply formats (`schema`), its inputs at an event (`context`), its protocol."""
