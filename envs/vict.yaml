# Conda environment for `snakemake --sdm conda`; mirrors requirements.txt (a test checks the pins agree).
# open3d also needs the system library libusb-1.0 (Debian/Ubuntu: apt-get install libusb-1.0-0).
name: vict
channels:
  - conda-forge
  - nodefaults
dependencies:
  - python=3.11
  - pip
  - pip:
      - torch==2.13.0
      - pycolmap==4.2.1
      - SimpleITK==2.5.8
      - pydicom==3.0.2
      - trimesh==5.2.4
      - open3d==0.20.0
      - numpy==2.4.6
      - scipy==1.17.1
      - pandas==3.1.2
      - matplotlib==3.11.2
      - seaborn==0.13.2
      - opencv-python-headless==5.1.0.95
      - scikit-image==0.26.0
      - pyyaml==6.0.4
      - jsonschema==4.26.0
      - imageio==2.38.2
      - imageio-ffmpeg==0.8.2
      - pillow==13.0.0
