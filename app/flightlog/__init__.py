"""The MCAP flight log: channels and schemas (:mod:`.schemas`), the recorder that writes them off
the control loop with an optional live view for the Foxglove app (:mod:`.writer`), and the reader
(:mod:`.reader`)."""

from app.flightlog.reader import (ChannelData, FlightLog, LogReadError, TickInput, frame_from_record, read_log,
                                  tail_loss_record)
from app.flightlog.writer import FlightRecorder, LiveView, as_data, flight_metadata, log_path, versions

__all__ = ["ChannelData", "FlightLog", "FlightRecorder", "LiveView", "LogReadError", "TickInput", "as_data",
           "flight_metadata", "frame_from_record", "log_path", "read_log", "tail_loss_record", "versions"]
