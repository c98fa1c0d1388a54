from helpers import AMC_FILES, BVH_FILES, data_file


def test_every_listed_file_is_present():
    """Every file SOURCES.md lists is present, so no data test below passes by finding nothing."""
    for f in BVH_FILES:
        assert data_file(f).stat().st_size > 0
    for amc, asf in AMC_FILES:
        assert data_file(amc).stat().st_size > 0 and data_file(asf).stat().st_size > 0
