name: napari-volume-puzzle
display_name: Volume Puzzle
schema_version: 0.2.0
contributions:
  commands:
    - id: napari-volume-puzzle.sample_sphere_puzzle
      title: Sphere puzzle (hidden word)
      python_name: napari_volume_puzzle._napari.sample_data:sphere_puzzle_sample
    - id: napari-volume-puzzle.sample_fibre_puzzle
      title: Fibre puzzle (orientation pattern)
      python_name: napari_volume_puzzle._napari.sample_data:fibre_puzzle_sample
    - id: napari-volume-puzzle.get_table_reader
      title: Read a segment attribute table
      python_name: napari_volume_puzzle._napari.reader:get_table_reader
    - id: napari-volume-puzzle.volume_puzzle_widget
      title: Volume Puzzle
      python_name: napari_volume_puzzle._napari.widget:VolumePuzzleWidget
  sample_data:
    - key: sphere_puzzle
      display_name: Sphere puzzle (hidden word)
      command: napari-volume-puzzle.sample_sphere_puzzle
    - key: fibre_puzzle
      display_name: Fibre puzzle (orientation pattern)
      command: napari-volume-puzzle.sample_fibre_puzzle
  readers:
    - command: napari-volume-puzzle.get_table_reader
      filename_patterns: ["*.csv", "*.parquet", "*.pq"]
      accepts_directories: false
  widgets:
    - command: napari-volume-puzzle.volume_puzzle_widget
      display_name: Volume Puzzle
