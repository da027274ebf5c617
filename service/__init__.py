"""The HTTP face of the service: FastAPI app, station client, `selfsample serve`.

Layers point one way: ``service -> worker -> selfsample``. The service never
imports torch; training happens only in the workers' job processes.
"""
