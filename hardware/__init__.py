"""The sim-to-real loop: RealSense D415 capture (``capture``), green-marker detection (``markers``), the
sheet's plane, layout matching and marker heights (``register``), the transfer error and the capture command
(``pipeline``), synthetic frames through the SDK's software device (``synthetic``) and the 1:1 template
(``template``).
"""
