"""mkdocs hook: the pictures the benchmarks and tests write (``benchmarks/results/*.png``) are
served from where they are, so the docs show the measured figures, not copies."""

from pathlib import Path

from mkdocs.structure.files import File


def on_files(files, config):
    root = Path(config["config_file_path"]).parent
    for picture in sorted((root / "benchmarks" / "results").glob("*.png")):
        files.append(File(picture.relative_to(root).as_posix(), str(root), config["site_dir"], config["use_directory_urls"]))
    return files
