"""The sim-to-real loop: RealSense D415 capture (``capture``), green-marker detection (``markers``), the
sheet's plane, layout matching and marker heights (``register``), the transfer error and the capture command
(``pipeline``), capture folders read back (``captured``), the calibration of the sheet's numbers to captures
(``calibrate``, with ``sheet_params``, ``identify``, ``calibration_report``, ``calibration_plots`` and
``run_folder``), synthetic frames through the SDK's software device (``synthetic``) and the 1:1 template
(``template``).
"""
