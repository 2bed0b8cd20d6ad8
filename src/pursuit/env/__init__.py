"""Env layer: the world behind the Gymnasium API; importing it registers ``pursuit/Pursuit-v0``."""

from pursuit.env.pursuit_env import ENV_ID, PursuitEnv, register

register()

__all__ = ["ENV_ID", "PursuitEnv", "register"]
