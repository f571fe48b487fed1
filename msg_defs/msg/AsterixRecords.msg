# The original ASTERIX records of one PlotBatch (internal, not part of the contract):
# topic /asterix/<radar_id>/records, published by asterix_in (and written by radar-bias
# import) beside /radar/<radar_id>/plots with the same header; record k is plot k of that
# batch. asterix_out re-sends these records with the corrected plot's range, azimuth and
# time written into I040 and I140, every other byte as received.
std_msgs/Header header        # stamp: the PlotBatch's stamp; frame_id: radar_id
string radar_id
uint8 category                # 48
uint8[] records               # the records back to back, as received (no block header)
uint32[] record_end           # end offset of each record in records, one per plot
uint8[] trailer               # complete data blocks to send after the records, as received (the radar's CAT034 messages up to this batch's end)
