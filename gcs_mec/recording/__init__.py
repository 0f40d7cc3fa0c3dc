"""Run records: the Rerun recording (.rrd), MAVLink telemetry logs (.tlog), QGC WPL detour files."""
