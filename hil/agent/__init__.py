"""The rig agent: claims runs from the service over REST and executes them (docs/service.md)."""

from hil.agent.client import ServiceClient, ServiceError
from hil.agent.worker import Agent, AgentSettings

__all__ = ["Agent", "AgentSettings", "ServiceClient", "ServiceError"]
