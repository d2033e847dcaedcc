name: holopose
display_name: holopose
contributions:
  commands:
    - id: holopose.get_reader
      python_name: holopose.napari_plugin._reader:napari_get_reader
      title: Open holograms and holopose pose files
    - id: holopose.sample_hologram
      python_name: holopose.napari_plugin._sample_data:simulated_hologram
      title: A simulated hologram
    - id: holopose.sample_stream
      python_name: holopose.napari_plugin._sample_data:simulated_stream
      title: A short simulated stream
    - id: holopose.setup_widget
      python_name: holopose.napari_plugin.setup_widget:SetupWidget
      title: Set-up
    - id: holopose.refocus_widget
      python_name: holopose.napari_plugin.refocus_widget:RefocusWidget
      title: Refocus and Z
    - id: holopose.decode_widget
      python_name: holopose.napari_plugin.decode_widget:DecodeWidget
      title: Decode X, Y, alpha
    - id: holopose.track_widget
      python_name: holopose.napari_plugin.track_widget:TrackWidget
      title: Track
  readers:
    - command: holopose.get_reader
      filename_patterns: ["*.tif", "*.tiff", "*.npy", "*.bin", "*.png", "*.jpg", "*.jpeg",
                          "*.bmp", "*.gif", "*.csv", "*.jsonl", "*.ndjson"]
      accepts_directories: false
  sample_data:
    - key: hologram
      display_name: Simulated hologram (1024 x 1024)
      command: holopose.sample_hologram
    - key: stream
      display_name: Simulated stream (16 frames)
      command: holopose.sample_stream
  widgets:
    - command: holopose.setup_widget
      display_name: Set-up
    - command: holopose.refocus_widget
      display_name: Refocus and Z
    - command: holopose.decode_widget
      display_name: Decode X, Y, alpha
    - command: holopose.track_widget
      display_name: Track
