"""EUROCONTROL ASTERIX in and out: CAT048 target reports, CAT034 service messages, CAT021
ADS-B reports, from raw block files, pcap captures and live UDP, into the contract's plot
batches; and CAT048 re-encoded with corrected values.

One module per job: ``blocks`` (data blocks, FSPEC and UAP record layouts over many
records at once), ``cat048``, ``cat034``, ``cat021`` (items and units of each category),
``stream`` (datagrams -> plot batches: time of day to UNIX time, units, sites, sectors),
``sites`` (the sites YAML: SAC/SIC -> radar id, position, noise), ``pcap`` (captures and
block files), ``udp`` (sockets: multicast join, sending), ``errors`` (errors and the
reasons bad bytes are counted under).

May import: radar_bias.model, radar_bias.io (the bag helpers).
"""
