"""windscope: a warehouse and replay tool for multirotor wind research."""

__version__ = "0.1.0"
