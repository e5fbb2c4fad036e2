"""Several ``roompose serve`` instances on one PostgreSQL: ownership, fencing, pose sharing.

``placement`` is pure (ids in, assignment out); ``leases`` is the SQL; ``ownership`` runs the
lease loop and starts/stops sensor sessions through the service's one hook; ``poseshare``
carries every owner's latest poses to the other instances over PostgreSQL ``LISTEN/NOTIFY``.
See docs/scaling.md.
"""
