"""RealSense capture of the fiducial markers and the transfer error (later issue). Not built yet."""
