"""The headset page: a static web page fed from Zenoh through a websocket gateway.

``gateway.HeadsetGateway`` serves ``static/`` and forwards the events the service
published (and ``bridges.follow`` accepted) and sends the page's reports on;
``messages`` holds what is sent; ``reports`` what the service records of the reports;
``PROTOCOL.md`` documents the websocket protocol for native headset apps.
"""
