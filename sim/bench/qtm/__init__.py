"""A Qualisys Track Manager (QTM) real-time protocol server for the bench.

It speaks enough of the QTM RT protocol (little-endian port, protocol 1.8 .. 1.25) that the
unmodified ``qtm-rt`` client and :mod:`mocap_bridge` work against it exactly as against a
real QTM. One file per job:

* :mod:`sim.bench.qtm.wire`: packet framing, component types and the packing of one frame;
* :mod:`sim.bench.qtm.commands`: the text commands' grammar (versions, components, frame
  rates, parameter groups) and the measurement state machine;
* :mod:`sim.bench.qtm.parameters_xml`: the ``getparameters`` XML document;
* :mod:`sim.bench.qtm.axes`: a QTM calibrated with another axis up than z (y up);
* :mod:`sim.bench.qtm.server`: :class:`~sim.bench.qtm.server.QtmServer`, the asyncio TCP
  server (on the caller's loop or on its own thread);
* :mod:`sim.bench.qtm.demo`: ``python -m sim.bench.qtm.demo``, a demo stream for bring-up.
"""
