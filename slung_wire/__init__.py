"""The wire contract between the mocap bridge and the flight application, which both import.

Pure (no I/O, no clock; zenoh and qtm-rt are not imported), so the bridge on the QTM PC needs
nothing of ``app`` (whose ``__init__`` handles the numba cache) and the app nothing of the bridge:

* :mod:`slung_wire.mocap_types` -- the value types of one mocap frame;
* :mod:`slung_wire.codec` -- the payload, schema v1, bytes in and out;
* :mod:`slung_wire.keys` -- the zenoh key names under a prefix;
* :mod:`slung_wire.sources` -- a sample's publisher identity and sequence (zenoh source info);
* :mod:`slung_wire.quaternions` -- the payload's orientation convention, quaternion <-> matrix;
* :mod:`slung_wire.checks` -- the input checks both ends use (numbers, ``HOST:PORT``).
"""
