"""``python -m vehicle_client``: the ``vehicle-client`` console entry."""

from vehicle_client.cli import main

main()
