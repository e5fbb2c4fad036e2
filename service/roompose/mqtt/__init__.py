"""MQTT for AGV controllers: VDA 5050 visualization, instantActions initPosition, roompose topics.

See docs/mqtt.md. ``MqttSettings`` / ``Vda5050Identity`` are importable without aiomqtt.
"""

from roompose.mqtt.config import MqttSettings, Vda5050Identity
from roompose.mqtt.payloads import InitPosition

__all__ = ["InitPosition", "MqttSettings", "Vda5050Identity"]
