"""Binary FBX: the node layer (``binary``), the asset reader (``reader``) and the writers (``writer``)."""
