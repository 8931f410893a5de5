"""Onboard and ground apart: the loop on the vehicle's computer, the dashboard on the ground.

``groundstation onboard`` runs the loop with an :class:`~groundstation.link.onboard.OnboardLink`
beside it; ``groundstation --remote ENDPOINT`` runs the dashboard over a
:class:`~groundstation.link.remote.RemoteRuntime`. They talk over Eclipse Zenoh
(session.py has the key space); codec.py has the messages.
"""
