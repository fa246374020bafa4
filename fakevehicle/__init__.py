"""fakevehicle: the bundled MAVLink 2 vehicle simulator (arrives with issue 3).

It stands alone: it never imports ``fleetctl`` or ``mission``, so its protocol behaviour is an
independent check of the orchestrator.
"""
