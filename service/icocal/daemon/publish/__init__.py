"""Publishing to a plant's MQTT broker: unit calibrations, session events, availability.

    Publisher       what the daemon holds: an outbox in the registry, drained in order
    BrokerConnection one paho-mqtt client and its network thread
    Topics          where each kind of message goes

See docs/mqtt.md for the topics, payloads and delivery guarantees.
"""

from icocal.daemon.publish.connection import BrokerConnection, BrokerState
from icocal.daemon.publish.errors import BrokerSetupError, PublishError
from icocal.daemon.publish.publisher import Publisher, PublisherStatus
from icocal.daemon.publish.topics import Topics

__all__ = [
    "BrokerConnection",
    "BrokerSetupError",
    "BrokerState",
    "PublishError",
    "Publisher",
    "PublisherStatus",
    "Topics",
]
